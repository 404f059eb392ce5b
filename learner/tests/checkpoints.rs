//! The shipped policies: every `checkpoints/CLASS/` loads, decodes its
//! validation set into feasible tours, and gives the greedy gap that
//! `checkpoints/README.md` states for it (to 0.05 percentage points), so the
//! README's figures stay measured ones; and every `train.toml` is a run the
//! learner accepts, its `[[history]]` running forward to the shipped step.

mod support;
use std::path::{Path, PathBuf};
use std::process::Command;
use support::data_dir;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// (class, stated greedy gap %) from the README's table: the column headed
/// `greedy gap %`, one row per policy named by its directory.
fn stated() -> Vec<(String, f64)> {
    let text = std::fs::read_to_string(root().join("checkpoints/README.md")).expect("checkpoints/README.md");
    let cells = |l: &str| -> Vec<String> { l.trim_matches('|').split('|').map(|c| c.trim().to_string()).collect() };
    // The table whose header has the column, down to its last row.
    let rows: Vec<Vec<String>> = text
        .lines()
        .skip_while(|l| !(l.starts_with('|') && cells(l).iter().any(|c| c == "greedy gap %")))
        .take_while(|l| l.starts_with('|'))
        .map(cells)
        .collect();
    let header = rows.first().expect("a table with a `greedy gap %` column");
    let col = header
        .iter()
        .position(|h| h == "greedy gap %")
        .expect("a `greedy gap %` column");
    rows.iter()
        .skip(2)
        .filter(|r| r.len() > col)
        .map(|r| {
            let class = r[0].trim_matches('`').to_string();
            let gap = r[col]
                .parse()
                .unwrap_or_else(|_| panic!("{class}: `{}` is not a number", r[col]));
            (class, gap)
        })
        .collect()
}

/// The shared set of the class, or, for a class the shared data lacks (open
/// routes), the project's own in docs/validation/ (with its references beside it).
fn validation_set(class: &str) -> PathBuf {
    let shared = data_dir().join(format!("{class}-v.jsonl"));
    if shared.exists() {
        return shared;
    }
    let own = root().join(format!("docs/validation/{class}-own.jsonl"));
    assert!(
        own.exists(),
        "{class}: neither {} nor {}",
        shared.display(),
        own.display()
    );
    own
}

#[test]
fn every_train_toml_loads_and_its_history_runs_forward_to_the_shipped_step() {
    let mut seen = 0;
    for e in std::fs::read_dir(root().join("checkpoints"))
        .unwrap()
        .filter_map(|e| e.ok())
    {
        let (toml_path, state) = (e.path().join("train.toml"), e.path().join("state.json"));
        if !toml_path.is_file() {
            continue;
        }
        let class = e.file_name().to_string_lossy().to_string();
        let o = Command::new(env!("CARGO_BIN_EXE_learner"))
            .current_dir(root())
            .arg("--config")
            .arg(&toml_path)
            .arg("--print-config")
            .output()
            .unwrap();
        let printed = String::from_utf8_lossy(&o.stdout).to_string();
        assert!(o.status.success(), "{class}: {}", String::from_utf8_lossy(&o.stderr));
        let config: toml::Value = toml::from_str(&printed).unwrap();
        assert_eq!(
            config["problem"].as_str(),
            Some(class.as_str()),
            "{class}: trains another class"
        );
        let steps: Vec<u64> = config
            .get("history")
            .and_then(|h| h.as_array())
            .map(|h| h.iter().map(|e| e["from_step"].as_integer().unwrap() as u64).collect())
            .unwrap_or_default();
        assert!(!steps.is_empty(), "{class}: train.toml has no [[history]]");
        assert!(
            steps.windows(2).all(|w| w[0] < w[1]),
            "{class}: history out of order: {steps:?}"
        );
        if state.is_file() {
            let shipped: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
            let step = shipped["step"].as_u64().unwrap();
            assert!(
                *steps.last().unwrap() <= step,
                "{class}: history at {steps:?}, shipped step {step}"
            );
        }
        seen += 1;
    }
    assert!(seen >= 4, "only {seen} train.toml files found");
}

#[test]
fn every_shipped_policy_gives_the_greedy_gap_the_readme_states() {
    let table = stated();
    let mut shipped: Vec<String> = std::fs::read_dir(root().join("checkpoints"))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("model.bpk").is_file())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    shipped.sort();
    let mut listed: Vec<String> = table.iter().map(|t| t.0.clone()).collect();
    listed.sort();
    assert_eq!(shipped, listed, "checkpoints/ and its README's table disagree");
    for (class, gap) in &table {
        let dir = root().join("checkpoints").join(class);
        let data = validation_set(class);
        let out = tempfile::NamedTempFile::new().unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_learner"))
            .args(["eval", "--solver", "model", "--decode", "greedy", "--checkpoint"])
            .arg(&dir)
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(out.path())
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{class}: {text}");
        let insts = problem::data::read_instances(&data).unwrap().items;
        let lines = problem::data::read_solutions(out.path()).unwrap().strict().unwrap();
        assert_eq!(lines.len(), insts.len(), "{class}");
        for (i, l) in insts.iter().zip(&lines) {
            problem::tour::checked_cost(i, &l.tour).unwrap_or_else(|e| panic!("{class} {}: {e}", i.name));
        }
        let measured: f64 = text
            .lines()
            .find(|l| l.starts_with("mean gap"))
            .and_then(|l| l.split_whitespace().nth(2))
            .and_then(|g| g.parse().ok())
            .unwrap_or_else(|| panic!("{class}: no gap in {text}"));
        assert!(
            (measured - gap).abs() <= 0.05,
            "{class}: greedy gap {measured:.4} % measured, {gap} % stated in checkpoints/README.md"
        );
    }
}
