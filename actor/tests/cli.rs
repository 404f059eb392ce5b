//! `actor` refuses bad flags at once, naming them, instead of retrying forever.

use std::process::Command;
use std::time::{Duration, Instant};

fn actor(args: &[&str]) -> (bool, String) {
    let t = Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_actor")).args(args).output().unwrap();
    assert!(t.elapsed() < Duration::from_secs(20), "{args:?} took {:?}", t.elapsed());
    (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn bad_flags_are_refused_with_the_flag_named() {
    for (args, needle) in [
        (&["--learner", "notaurl"][..], "--learner `notaurl`"),
        (&["--learner", "http://host"][..], "http://HOST:PORT"),
        (&["--workers", "0"][..], "--workers"),
        (&["--id", "1000"][..], "--id"),
        (&["--run", "a/b"][..], "run name `a/b`"),
    ] {
        let (ok, err) = actor(args);
        assert!(!ok && err.contains(needle), "{args:?}: {err}");
    }
}
