//! Three hosts on one machine: the learner in one Linux network namespace,
//! an actor in each of two others, joined by veth pairs with their own
//! addresses, training a short pdp10 run over gRPC. The test makes and
//! removes the namespaces itself (it needs root and `ip`); where it cannot,
//! it says why on stderr and is skipped, or fails when
//! CAADRL_REQUIRE_NETNS=1 (as `.ci/run` sets it where it runs as root).

mod support;
use std::process::Command;
use std::time::Duration;
use support::procs::*;

/// The namespaces, removed (with their veth ends) when dropped.
struct Namespaces(Vec<String>);

impl Drop for Namespaces {
    fn drop(&mut self) {
        for ns in &self.0 {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

fn ip(args: &[&str]) -> Result<(), String> {
    let o = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run `ip`: {e}"))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr).trim()
        ))
    }
}

/// Learner namespace `l` with 10.77.k.1 towards actor namespace k (10.77.k.2), k = 1, 2.
fn make_hosts(tag: &str) -> Result<Namespaces, String> {
    let l = format!("cl-{tag}");
    let mut made = Namespaces(vec![]);
    ip(&["netns", "add", &l])?;
    made.0.push(l.clone());
    ip(&["-n", &l, "link", "set", "lo", "up"])?;
    for k in 1..=2 {
        let a = format!("ca{k}-{tag}");
        ip(&["netns", "add", &a])?;
        made.0.push(a.clone());
        let (vl, va) = (format!("vl{k}"), format!("va{k}"));
        ip(&[
            "-n", &l, "link", "add", &vl, "type", "veth", "peer", "name", &va, "netns", &a,
        ])?;
        ip(&["-n", &l, "addr", "add", &format!("10.77.{k}.1/24"), "dev", &vl])?;
        ip(&["-n", &a, "addr", "add", &format!("10.77.{k}.2/24"), "dev", &va])?;
        for (ns, dev) in [(&l, &vl), (&a, &va)] {
            ip(&["-n", ns, "link", "set", dev, "up"])?;
        }
        ip(&["-n", &a, "link", "set", "lo", "up"])?;
    }
    Ok(made)
}

fn in_ns(ns: &str, bin: &std::path::Path, args: &[String]) -> Proc {
    let mut a = vec!["netns".to_string(), "exec".into(), ns.into(), bin.display().to_string()];
    a.extend(args.iter().cloned());
    Proc::start(std::path::Path::new("ip"), &a)
}

#[test]
fn learner_and_two_actors_in_separate_network_namespaces_train_over_grpc() {
    let tag = std::process::id().to_string();
    let hosts = match make_hosts(&tag) {
        Ok(h) => h,
        Err(why) => {
            assert!(
                std::env::var("CAADRL_REQUIRE_NETNS").as_deref() != Ok("1"),
                "network namespaces required but unavailable: {why}"
            );
            eprintln!("SKIPPED learner_and_two_actors_in_separate_network_namespaces: {why} (needs root and iproute2)");
            return;
        }
    };
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-netns-{tag}");
    let args = learner_args(
        dir.path(),
        &run,
        &[
            "--bind",
            "0.0.0.0",
            "--port",
            "50051",
            "--max-steps",
            "12",
            "--max-staleness",
            "4",
        ],
    );
    let mut l = in_ns(&hosts.0[0], std::path::Path::new(env!("CARGO_BIN_EXE_learner")), &args);
    l.wait_for("gRPC on 0.0.0.0:50051", Duration::from_secs(60));
    let actor_args = |k: u32| -> Vec<String> {
        [
            "--learner",
            &format!("http://10.77.{k}.1:50051"),
            "--run",
            &run,
            "--workers",
            "1",
            "--id",
            &k.to_string(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let mut a1 = in_ns(&hosts.0[1], &actor_bin(), &actor_args(1));
    let mut a2 = in_ns(&hosts.0[2], &actor_bin(), &actor_args(2));
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    for a in [&mut a1, &mut a2] {
        let (ok, text) = a.finish(Duration::from_secs(30));
        assert!(ok && text.contains("the run is finished"), "actor:\n{text}");
    }
    check_honest_run(dir.path(), 12, &["1", "2"]);
}
