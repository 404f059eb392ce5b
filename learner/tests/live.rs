//! The live view (`learner --live PORT`) watched by Foxglove's own WebSocket
//! client (npm `@foxglove/ws-protocol`, run by Node: tests/live/client.cjs),
//! as a person watching a run in Foxglove would.
//!
//! The client's packages are installed by `.ci/run` (see
//! tests/live/package.json); without them this test says how to install
//! them and passes, unless `CAADRL_REQUIRE_LIVE_CLIENT` is set (as CI sets it).

mod support;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;
use support::cli::p;
use support::procs::*;

/// Where the client's node_modules are: `$CAADRL_LIVE_CLIENT`, else the
/// place `.ci/run` installs them.
fn client_modules() -> Option<PathBuf> {
    let dir = std::env::var_os("CAADRL_LIVE_CLIENT")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/caadrl/live-client/node_modules")))?;
    let node = Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    let found = node && dir.join("@foxglove/ws-protocol").is_dir() && dir.join("protobufjs").is_dir();
    if !found {
        let how = "apt-get install nodejs npm; npm install --prefix ~/.cache/caadrl/live-client \
                   $(node -p 'Object.entries(require(\"./learner/tests/live/package.json\").dependencies).map(([k,v])=>k+\"@\"+v).join(\" \")')";
        assert!(
            std::env::var_os("CAADRL_REQUIRE_LIVE_CLIENT").is_none(),
            "CAADRL_REQUIRE_LIVE_CLIENT is set but node or the client's packages are missing in {}: {how}",
            dir.display()
        );
        eprintln!("SKIPPED: Foxglove's client is not installed ({}): {how}", dir.display());
        return None;
    }
    Some(dir)
}

/// Runs the client against `url` for the `topics`; its decoded messages.
fn watch(modules: &Path, url: &str, topics: &[&str]) -> Vec<Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/live/client.cjs");
    // The script ends itself after 120 s; the test's own bound is the same.
    let out = Command::new("node")
        .arg(&script)
        .arg(url)
        .arg("120")
        .args(topics)
        .env("NODE_PATH", modules)
        .output()
        .expect("node runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the client failed ({}):\n{}\n{stdout}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

/// With an auth token, a client that brings it subscribes to /train/metrics
/// and /eval/route and decodes both with the schemas the server advertised;
/// a raw-garbage connection and a client that sends junk and subscribes to
/// channels that do not exist come first and leave training running.
#[test]
fn foxglove_client_watches_metrics_and_routes_live_and_bad_clients_do_not_disturb_training() {
    let Some(modules) = client_modules() else { return };
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-live-{}", std::process::id());
    let val = dir.path().join("val.jsonl");
    let made = support::cli::learner(&[
        "generate",
        "--problem",
        "pdp10-cluster",
        "--count",
        "2",
        "--seed",
        "5",
        "--out",
        p(&val),
    ]);
    assert!(made.status.success(), "{}", support::cli::text(&made));
    let token = dir.path().join("token");
    std::fs::write(&token, "live-view-token-0123456789\n").unwrap();
    let log_dir = dir.path().join("log");
    let mut l = learner(
        &log_dir,
        &run,
        &[
            "--actors",
            "1",
            "--actor-bin",
            p(&actor_bin()),
            "--live",
            "0",
            "--auth-token-file",
            p(&token),
            "--validate",
            p(&val),
            "--eval-every",
            "2",
            "--max-steps",
            "100000",
        ],
    );
    let line = l.wait_for("live view for Foxglove on ws://", Duration::from_secs(60));
    assert!(
        line.contains("/?token="),
        "the line says how to bring the token: {line}"
    );
    let address = line.split("ws://").nth(1).unwrap().split('/').next().unwrap();
    assert!(address.starts_with("127.0.0.1:"), "loopback by default: {line}");
    let url = format!("ws://{address}/?token=live-view-token-0123456789");

    let seen = watch(&modules, &url, &["/train/metrics", "/eval/route"]);
    let on = |topic: &str| -> Vec<&Value> { seen.iter().filter(|m| m["topic"] == topic).collect() };
    let metrics = on("/train/metrics");
    assert!(
        metrics.iter().all(|m| m["schema"] == "caadrl.v1.TrainMetrics"),
        "{metrics:?}"
    );
    let steps: Vec<u64> = metrics.iter().map(|m| m["message"]["step"].as_u64().unwrap()).collect();
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "steps go on: {steps:?}");
    let routes = on("/eval/route");
    let route = &routes[0]["message"]["entities"][0];
    assert_eq!(routes[0]["schema"], "foxglove.SceneUpdate");
    assert_eq!(route["frame_id"], "pdp", "{route}");
    // pdp10: the closed tour's line visits the depot and 10 customers.
    assert_eq!(route["lines"][1]["points"].as_array().unwrap().len(), 11, "{route}");
    assert_eq!(route["spheres"].as_array().unwrap().len(), 10);

    // Training went on through all of it, and stops as a user stops it.
    wait_more_steps(&log_dir, 2);
    signal(l.child.id(), "-INT");
    let (ok, out) = l.finish(Duration::from_secs(60));
    assert!(ok, "{out}");
    assert!(out.contains("interrupted at step"), "{out}");
}
