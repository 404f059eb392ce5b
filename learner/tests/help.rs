//! `learner --help` states the training server's defaults, and they are the
//! configuration's: every `[default: V]` of a flag equals what
//! `learner --print-config` resolves with no flags at all; `learner train
//! --help` states the same optimiser defaults.

use std::collections::BTreeMap;
use std::process::Command;

fn learner(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(args)
        .env("COLUMNS", "100")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "learner {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Each option's `[default: V]` from a `--help` text, by flag name with `_`
/// (the config's field name), wherever clap wrapped the line.
fn stated_defaults(help: &str) -> BTreeMap<String, String> {
    let mut blocks: Vec<String> = Vec::new();
    for line in help.lines() {
        let t = line.trim_start();
        if t.starts_with("--") || (t.starts_with('-') && t.chars().nth(2) == Some(',')) {
            blocks.push(String::new());
        }
        if let Some(b) = blocks.last_mut() {
            b.push(' ');
            b.push_str(t);
        }
    }
    blocks
        .iter()
        .filter_map(|b| {
            let b = b.split_whitespace().collect::<Vec<_>>().join(" ");
            let name = b.split("--").nth(1)?.split([' ', '=', '<']).next()?.replace('-', "_");
            let v = b.split("[default: ").nth(1)?.split(']').next()?.to_string();
            Some((name, v))
        })
        .collect()
}

#[test]
fn every_server_default_in_help_is_the_configurations() {
    let help = learner(&["--help"]);
    let stated = stated_defaults(&help);
    let config: toml::Table = toml::from_str(&learner(&["--print-config"])).unwrap();
    let mut checked = 0;
    for (flag, v) in &stated {
        let optim = config.get("optim").and_then(|o| o.get(flag.as_str()));
        let field = config.get(flag.as_str()).or(optim);
        let Some(field) = field else {
            // Not a value of the file: the options that are unset by default.
            assert!(
                ["none", "runs/RUN", "`actor` beside this executable"].contains(&v.as_str()),
                "--{flag}: default `{v}` in --help, but no such field in --print-config"
            );
            continue;
        };
        let want = match field {
            toml::Value::String(s) => s.clone(),
            other => other.to_string(),
        };
        assert_eq!(v, &want, "--{flag}: --help says {v}, the configuration is {want}");
        checked += 1;
    }
    // The flags a user tunes first must state theirs.
    for flag in [
        "batch_size",
        "max_staleness",
        "port",
        "actors",
        "actor_nice",
        "lr",
        "seed",
        "max_steps",
    ] {
        assert!(
            stated.contains_key(flag),
            "--{flag} states no default in --help:\n{help}"
        );
    }
    assert!(checked >= 15, "only {checked} defaults compared:\n{help}");
}

#[test]
fn the_single_process_trainer_states_the_same_optimiser_defaults() {
    let server = stated_defaults(&learner(&["--help"]));
    let train = stated_defaults(&learner(&["train", "--help"]));
    let mut shared = 0;
    for flag in [
        "lr",
        "lr_gamma",
        "symmetries",
        "leader_weight",
        "self_imitation",
        "imitation_samples",
        "imitation_search",
        "imitation_search_rounds",
        "imitation_exact",
        "imitation_starts",
        "imitation_targets",
        "imitation_heuristic",
    ] {
        let (a, b) = (server.get(flag), train.get(flag));
        assert!(
            a.is_some() && a == b,
            "--{flag}: `learner` says {a:?}, `learner train` says {b:?}"
        );
        shared += 1;
    }
    assert_eq!(shared, 12);
}
