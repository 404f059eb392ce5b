//! Real processes for the system tests: a learner and actors started with
//! their stderr collected, and what they leave behind read back.

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// A small, fast model; every test's processes share it.
pub const MODEL: &str = r#"{"n_layers":2,"d_model":32,"n_heads":4,"d_ff":64}"#;

/// The `actor` binary beside the learner's. `cargo test --workspace` (the
/// README's test command) builds it; `cargo test -p learner` alone neither
/// builds nor refreshes another package's binary, and a stale actor would
/// test old code, so a missing or older one stops the test with what to run.
pub fn actor_bin() -> PathBuf {
    let path = Path::new(env!("CARGO_BIN_EXE_learner")).with_file_name("actor");
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    // What the actor is built from (not the other crates, tests or benches).
    let newest_source = [
        "actor/src",
        "common/problem/src",
        "common/policy/src",
        "common/transport/src",
        "proto",
    ]
    .iter()
    .flat_map(|d| walk(&root.join(d)))
    .filter_map(|f| modified(&f))
    .max();
    assert!(
        path.is_file() && modified(&path) >= newest_source,
        "{} is missing or older than its sources: run `cargo build -p actor` (or `cargo test --workspace`, which builds it)",
        path.display()
    );
    path
}

/// A child process whose stderr lines are collected, killed if dropped.
pub struct Proc {
    pub child: Child,
    lines: mpsc::Receiver<String>,
    pub seen: Vec<String>,
}

impl Proc {
    pub fn start(bin: &Path, args: &[String]) -> Proc {
        let mut child = Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, rx) = mpsc::channel();
        let err = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        Proc {
            child,
            lines: rx,
            seen: Vec::new(),
        }
    }

    /// Waits for a line containing `needle`.
    pub fn wait_for(&mut self, needle: &str, timeout: Duration) -> String {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Ok(l) = self.lines.recv_timeout(Duration::from_millis(100)) {
                self.seen.push(l.clone());
                if l.contains(needle) {
                    return l;
                }
            }
        }
        panic!("no `{needle}` within {timeout:?}; output:\n{}", self.seen.join("\n"));
    }

    /// Waits for the exit (killing the process past the timeout) and returns
    /// success and all output.
    pub fn finish(&mut self, timeout: Duration) -> (bool, String) {
        let end = Instant::now() + timeout;
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break Some(s);
            }
            if Instant::now() > end {
                let _ = self.child.kill();
                break None;
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        std::thread::sleep(Duration::from_millis(100));
        self.seen.extend(self.lines.try_iter());
        let text = self.seen.join("\n");
        (status.is_some_and(|s| s.success()), text)
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn learner_args(dir: &Path, run: &str, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "--problem",
        "pdp10-cluster",
        "--run",
        run,
        "--log-dir",
        dir.to_str().unwrap(),
        "--port",
        "0",
        "--bind",
        "127.0.0.1",
        "--model",
        MODEL,
        "--lr",
        "1e-3",
        "--batch-size",
        "32",
        "--actor-batch",
        "8",
        "--checkpoint-every",
        "1000",
    ]
    .chunks(2)
    .filter(|kv| !extra.contains(&kv[0]))
    .flatten()
    .map(|s| s.to_string())
    .collect();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

pub fn learner(dir: &Path, run: &str, extra: &[&str]) -> Proc {
    Proc::start(Path::new(env!("CARGO_BIN_EXE_learner")), &learner_args(dir, run, extra))
}

pub fn actor(args: &[&str]) -> Proc {
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    Proc::start(&actor_bin(), &args)
}

/// The gRPC URL the learner printed (waiting for the line).
pub fn grpc_url(l: &mut Proc) -> String {
    url_in(&l.wait_for("gRPC on ", Duration::from_secs(60)))
}

pub fn url_in(line: &str) -> String {
    let addr = line
        .split("gRPC on ")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap();
    format!("http://{addr}")
}

pub fn summary(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

pub fn metrics(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

pub fn u(v: &Value, k: &str) -> u64 {
    v[k].as_u64().unwrap_or_else(|| panic!("{k} in {v}"))
}

/// Every trajectory received is accounted for; none was rejected; both
/// actors delivered; the cost fell.
pub fn check_honest_run(dir: &Path, steps: u64, actor_ids: &[&str]) {
    let s = summary(dir);
    assert_eq!(u(&s, "steps"), steps, "{s}");
    let rejected: u64 = s["rejected"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(rejected, 0, "{s}");
    assert_eq!(
        u(&s, "received"),
        u(&s, "trained") + u(&s, "dropped_stale") + u(&s, "dropped_at_shutdown"),
        "{s}"
    );
    assert_eq!(u(&s, "trained"), steps * 32 * 5, "{s}");
    for id in actor_ids {
        assert!(s["actors"][id]["batches"].as_u64().unwrap_or(0) > 0, "actor {id}: {s}");
    }
    let m = metrics(dir);
    assert_eq!(m.len() as u64, steps);
    let version: Vec<u64> = m.iter().map(|r| u(r, "version")).collect();
    assert_eq!(version, (1..=steps).collect::<Vec<_>>());
    let cost = |r: &[Value]| r.iter().map(|x| x["mean_cost"].as_f64().unwrap()).sum::<f64>() / r.len() as f64;
    let (first, last) = (cost(&m[..4]), cost(&m[m.len() - 4..]));
    assert!(last < first, "training cost did not fall: {first:.3} -> {last:.3}");
}

/// The run's MCAP log: `learner replay --retrain` reproduces the logged
/// losses from the logged episodes, and the episodes are exactly the
/// trajectories trained on.
pub fn check_log(dir: &Path) {
    let log = dir.join("run.mcap");
    let o = super::cli::learner(&["replay", super::cli::p(&log), "--summary", "--retrain"]);
    let text = super::cli::text(&o);
    assert!(o.status.success() && text.contains("losses match the log"), "{text}");
    assert!(text.contains("(holds)") && !text.contains("DOES NOT HOLD"), "{text}");
    let trained = u(&summary(dir), "trained");
    assert!(
        text.contains(&format!(" {trained} trajectories")),
        "episodes logged != trained ({trained}): {text}"
    );
}

/// Every file under `dir`.
fn walk(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return vec![];
    };
    entries
        .filter_map(|e| e.ok())
        .flat_map(|e| {
            let p = e.path();
            if p.is_dir() { walk(&p) } else { vec![p] }
        })
        .collect()
}

/// One honest-looking batch of `count` pdp10 instances: tours that visit all
/// pickups, then all deliveries, with their true costs.
pub fn batch(run: &str, count: usize) -> (Vec<problem::Instance>, proto::v1::TrajectoryBatch) {
    let insts: Vec<problem::Instance> =
        problem::Generator::new(problem::ProblemClass::new(5, problem::Distribution::Cluster), 99)
            .take(count)
            .collect();
    let tour: Vec<usize> = (1..=10).collect();
    let rollouts = insts
        .iter()
        .flat_map(|i| {
            let cost = problem::tour::tour_cost(i, &tour);
            (0..5).map(move |_| proto::v1::Rollout {
                actions: (1..=10).collect(),
                behaviour_log_prob: -3.0,
                cost,
            })
        })
        .collect();
    let msg = proto::v1::TrajectoryBatch {
        protocol_version: proto::PROTOCOL_VERSION,
        run: run.into(),
        actor_id: 77,
        worker_id: 0,
        sequence: 0,
        weights_version: 0,
        rollouts_per_instance: 5,
        instances: insts
            .iter()
            .map(|i| proto::v1::Instance {
                name: i.name.clone(),
                coords: i.coords().iter().flatten().copied().collect(),
                open_route: false,
            })
            .collect(),
        rollouts,
        mean_p_stay: 0.5,
        targets: Vec::new(),
    };
    (insts, msg)
}

/// A stream of the given messages for a client-streaming call.
pub fn tokio_stream(
    v: Vec<proto::v1::TrajectoryBatch>,
) -> impl tonic::IntoStreamingRequest<Message = proto::v1::TrajectoryBatch> {
    tokio_stream::iter(v)
}

pub fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill").args([sig, &pid.to_string()]).status().unwrap();
    assert!(ok.success(), "kill {sig} {pid}");
}

pub fn wait_steps(dir: &Path, at_least: usize) {
    let end = Instant::now() + Duration::from_secs(180);
    while metrics(dir).len() < at_least {
        assert!(Instant::now() < end, "training stalled before {at_least} steps");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits until the run has logged `more` steps beyond those logged now.
pub fn wait_more_steps(dir: &Path, more: usize) {
    wait_steps(dir, metrics(dir).len() + more);
}

/// The step of the checkpoint in the run's log dir.
pub fn checkpoint_step(dir: &Path) -> u64 {
    let state: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("checkpoint/state.json")).unwrap()).unwrap();
    u(&state, "step")
}

pub fn pid_in(line: &str) -> u32 {
    line.split("pid ")
        .nth(1)
        .unwrap()
        .trim_end_matches(')')
        .parse()
        .unwrap()
}

/// The identity of the run's MCAP log: every trajectory received was
/// trained on, dropped stale, rejected or dropped at shutdown.
pub fn accounting_holds(dir: &Path) -> proto::v1::Accounting {
    accounting_holds_in(&dir.join("run.mcap"))
}

/// The same for the log at `log` (a resumed run's `run-from-step-N.mcap`).
pub fn accounting_holds_in(log: &Path) -> proto::v1::Accounting {
    let r = runlog::read(log).unwrap();
    let a = r
        .events
        .iter()
        .find_map(|e| e.accounting.clone())
        .expect("an accounting");
    let rejected: u64 = a.rejected.values().sum();
    assert_eq!(
        a.received,
        a.trained + a.dropped_stale + rejected + a.dropped_at_shutdown,
        "{a:?}"
    );
    a
}
