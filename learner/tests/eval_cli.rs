//! `learner eval` and `learner generate` as a user runs them: real processes,
//! real files.

use std::path::Path;
use std::process::Output;

mod support;
use support::cli::{arrowheads, learner, p, text};
use support::data_dir;

#[test]
fn exact_eval_matches_references_and_writes_feasible_lines() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.jsonl");
    let data = data_dir().join("pdp10-cluster-v.jsonl");
    let o = learner(&["eval", "--data", p(&data), "--solver", "exact", "--out", p(&out)]);
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("using references from"), "{t}");
    assert!(t.contains("over 100 instances with a reference (0 without)"), "{t}");
    let gap_line = t.lines().find(|l| l.starts_with("mean gap")).unwrap();
    let gap: f64 = gap_line.split_whitespace().nth(2).unwrap().parse().unwrap();
    assert!(gap.abs() < 1e-4, "{gap_line}");
    let insts = problem::data::read_instances(&data).unwrap().items;
    let lines = problem::data::read_solutions(&out).unwrap().strict().unwrap();
    assert_eq!(lines.len(), 100);
    for (i, l) in insts.iter().zip(&lines) {
        assert_eq!(i.name, l.name);
        let cost = problem::tour::checked_cost(i, &l.tour).unwrap();
        assert!((cost - l.cost).abs() < 1e-12);
        assert!(l.time_s >= 0.0);
    }
}

#[test]
fn exact_refuses_instances_too_large_for_memory() {
    let data = data_dir().join("pdp80-cluster-v.jsonl");
    let o = learner(&["eval", "--data", p(&data), "--solver", "exact"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("n = 40 pairs needs"), "{}", text(&o));
}

#[test]
fn bad_lines_refuse_the_file_unless_skip_bad() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.jsonl");
    let good = std::fs::read_to_string(data_dir().join("pdp10-uniform-v.jsonl")).unwrap();
    let mut lines: Vec<&str> = good.lines().take(3).collect();
    let truncated = &lines[1][..40].to_string();
    lines[1] = truncated;
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let o = learner(&["eval", "--data", p(&bad), "--solver", "nearest", "--no-refs"]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(t.contains("bad.jsonl:2: invalid JSON"), "{t}");
    assert!(t.contains("--skip-bad"), "{t}");
    let o = learner(&[
        "eval",
        "--data",
        p(&bad),
        "--solver",
        "nearest",
        "--no-refs",
        "--skip-bad",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("read 2, skipped 1"), "{t}");
    assert!(t.contains("(2 instances, 1 bad lines skipped)"), "{t}");
}

#[test]
fn tsplib_files_are_solved_and_their_errors_named() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("tiny.pdtsp");
    let body = "NAME : tiny\nTYPE : PDTSP\nDIMENSION : 5\nEDGE_WEIGHT_TYPE : EUC_2D\nNODE_COORD_SECTION\n\
1 50 50\n2 10 20\n3 30 40\n4 70 80\n5 90 10\nPICKUP_AND_DELIVERY_SECTION\n1 0 0 0 0 0 0\n2 0 0 0 0 0 5\n\
3 0 0 0 0 0 4\n4 0 0 0 0 3 0\n5 0 0 0 0 2 0\nDEPOT_SECTION\n1\n-1\nEOF\n";
    std::fs::write(&f, body).unwrap();
    let o = learner(&["eval", "--data", p(&f), "--solver", "exact"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("(1 instances)"));
    std::fs::write(&f, body.replace("5 0 0 0 0 2 0", "5 0 0 0 0 3 0")).unwrap();
    let o = learner(&["eval", "--data", p(&f), "--solver", "exact"]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("tiny.pdtsp:") && t.contains("field `PICKUP_AND_DELIVERY_SECTION`"),
        "{t}"
    );
}

#[test]
fn generate_writes_what_eval_reads() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("g.jsonl");
    let o = learner(&[
        "generate",
        "--problem",
        "pdp20-cluster",
        "--seed",
        "710020002",
        "--count",
        "100",
        "--prefix",
        "pdp20-cluster-v",
        "--out",
        p(&out),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    // Same instances as the public file, so the public references apply.
    let refs = data_dir().join("pdp20-cluster-v.ref.jsonl");
    let o = learner(&["eval", "--data", p(&out), "--refs", p(&refs), "--solver", "heuristic"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("over 100 instances with a reference"), "{}", text(&o));
    let o = learner(&[
        "generate",
        "--problem",
        "pdp21-cluster",
        "--seed",
        "1",
        "--out",
        p(&out),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("even number"), "{}", text(&o));
}

#[test]
fn train_then_eval_with_the_model_solver() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ckpt");
    let small = r#"{"d_model": 16, "n_layers": 1, "n_heads": 2, "d_ff": 32}"#;
    let o = learner(&[
        "train",
        "--problem",
        "pdp10-cluster",
        "--steps",
        "3",
        "--batch-size",
        "8",
        "--model",
        small,
        "--out",
        p(&ckpt),
        "--checkpoint-every",
        "2",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(ckpt.join("state.json").exists() && ckpt.join("model.bpk").exists());
    let o = learner(&[
        "train",
        "--problem",
        "pdp10-cluster",
        "--steps",
        "1",
        "--batch-size",
        "8",
        "--out",
        p(&ckpt),
        "--resume",
        "--lr",
        "0.00003",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("resumed") && text(&o).contains("(step 4)"),
        "{}",
        text(&o)
    );
    // A rate given with --resume replaces the checkpoint's (and is saved with it).
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ckpt.join("state.json")).unwrap()).unwrap();
    assert_eq!(state["optim"]["lr"].as_f64(), Some(0.00003), "{state}");
    // An exported policy starts another run at its step, with a fresh optimiser.
    let (exported, warm) = (dir.path().join("exported"), dir.path().join("warm"));
    let o = learner(&["export", "--checkpoint", p(&ckpt), "--out", p(&exported)]);
    assert!(o.status.success(), "{}", text(&o));
    let o = learner(&[
        "train",
        "--problem",
        "pdp10-cluster",
        "--steps",
        "1",
        "--batch-size",
        "8",
        "--init-from",
        p(&exported),
        "--out",
        p(&warm),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("starting from the policy") && text(&o).contains("(step 5)"),
        "{}",
        text(&o)
    );
    let o = learner(&[
        "train",
        "--problem",
        "pdp10-cluster",
        "--init-from",
        p(&exported),
        "--resume",
        "--out",
        p(&warm),
    ]);
    assert!(!o.status.success() && text(&o).contains("--resume"), "{}", text(&o));
    // The symmetric baseline: a batch that is no multiple of it is refused,
    // naming the flag; given with --resume it replaces the checkpoint's.
    let resume_with = |k: &str| {
        learner(&[
            "train",
            "--problem",
            "pdp10-cluster",
            "--steps",
            "1",
            "--batch-size",
            "8",
            "--symmetries",
            k,
            "--out",
            p(&warm),
            "--resume",
        ])
    };
    let o = resume_with("3");
    assert!(
        !o.status.success() && text(&o).contains("multiple of --symmetries (3)"),
        "{}",
        text(&o)
    );
    let o = resume_with("2");
    assert!(o.status.success() && !text(&o).contains("warning"), "{}", text(&o));
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(warm.join("state.json")).unwrap()).unwrap();
    assert_eq!(state["optim"]["symmetries"].as_u64(), Some(2), "{state}");
    let o = resume_with("8");
    assert!(
        o.status.success() && text(&o).contains("only its first 2"),
        "{}",
        text(&o)
    );
    // Leader Reward's weight: below 1 refused naming the flag; given with
    // --resume it replaces the checkpoint's.
    let leader = |w: &str| {
        let args = [
            "train",
            "--problem",
            "pdp10-cluster",
            "--steps",
            "1",
            "--batch-size",
            "8",
        ];
        learner(&[&args[..], &["--leader-weight", w, "--out", p(&warm), "--resume"][..]].concat())
    };
    let o = leader("0.5");
    assert!(
        !o.status.success() && text(&o).contains("--leader-weight must be a number >= 1"),
        "{}",
        text(&o)
    );
    let o = leader("2.5");
    assert!(o.status.success(), "{}", text(&o));
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(warm.join("state.json")).unwrap()).unwrap();
    assert_eq!(state["optim"]["leader_weight"].as_f64(), Some(2.5), "{state}");
    // A setting no flag gives keeps the checkpoint's (--symmetries 8 above).
    assert_eq!(state["optim"]["symmetries"].as_u64(), Some(8), "{state}");
    // The learner's own target options beside the default actors' targets:
    // refused, and the message names the flag that allows them.
    let o = learner(&[
        "train",
        "--problem",
        "pdp10-cluster",
        "--steps",
        "1",
        "--imitation-search",
        "--out",
        p(&dir.path().join("search")),
    ]);
    assert!(
        !o.status.success()
            && text(&o).contains("--imitation-search shapes the learner's own targets")
            && text(&o).contains("set --imitation-targets learner"),
        "{}",
        text(&o)
    );
    let data = data_dir().join("pdp10-cluster-v.jsonl");
    let insts = problem::data::read_instances(&data).unwrap().items;
    for decode in [
        ["--decode", "greedy", "--augment", "1"],
        ["--decode", "sample:16", "--augment", "8"],
    ] {
        let out = dir.path().join("m.jsonl");
        let mut args = vec![
            "eval",
            "--data",
            p(&data),
            "--solver",
            "model",
            "--checkpoint",
            p(&ckpt),
            "--out",
            p(&out),
        ];
        args.extend(decode);
        let o = learner(&args);
        assert!(o.status.success(), "{}", text(&o));
        assert!(text(&o).contains("over 100 instances with a reference"), "{}", text(&o));
        let lines = problem::data::read_solutions(&out).unwrap().strict().unwrap();
        for (i, l) in insts.iter().zip(&lines) {
            assert!((problem::tour::checked_cost(i, &l.tour).unwrap() - l.cost).abs() < 1e-9);
        }
    }
    let fails_with = |extra: &[&str], needle: &str| {
        let mut args = vec!["eval", "--data", p(&data), "--solver", "model"];
        args.extend(extra);
        let o = learner(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(text(&o).contains(needle), "{args:?}: {}", text(&o));
    };
    fails_with(&[], "--checkpoint");
    fails_with(&["--checkpoint", p(dir.path()), "--decode", "beam"], "sample:K");
    fails_with(&["--checkpoint", p(dir.path())], "a checkpoint directory");
}

/// The first `count` instances of a shared set and their references, as a
/// set of its own in `dir` (with its `.ref.jsonl` beside it).
fn head_of(set: &str, count: usize, dir: &Path) -> std::path::PathBuf {
    let take = |from: &str, to: &Path| {
        let text = std::fs::read_to_string(data_dir().join(from)).unwrap();
        let lines: Vec<&str> = text.lines().take(count).collect();
        std::fs::write(to, lines.join("\n") + "\n").unwrap();
    };
    let data = dir.join(format!("{set}.jsonl"));
    take(&format!("{set}.jsonl"), &data);
    take(&format!("{set}.ref.jsonl"), &dir.join(format!("{set}.ref.jsonl")));
    data
}

fn small_checkpoint(dir: &Path) -> std::path::PathBuf {
    let ckpt = dir.join("ckpt");
    let small = r#"{"d_model": 16, "n_layers": 1, "n_heads": 2, "d_ff": 32}"#;
    let o = learner(&[
        "train",
        "--problem",
        "pdp10-cluster",
        "--steps",
        "2",
        "--batch-size",
        "8",
        "--model",
        small,
        "--out",
        p(&ckpt),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    ckpt
}

#[test]
fn the_report_table_is_recomputed_from_its_own_solution_lines() {
    let dir = tempfile::tempdir().unwrap();
    let data = head_of("pdp10-cluster-v", 12, dir.path());
    let ckpt = small_checkpoint(dir.path());
    let cases = dir.path().join("cases.toml");
    std::fs::write(
        &cases,
        format!(
            r#"title = "test table"
[[case]]
data = "{d}"
solver = "exact"
[[case]]
data = "{d}"
solver = "nearest"
[[case]]
label = "tiny model"
data = "{d}"
solver = "model"
checkpoint = "{c}"
decode = "sample:8"
augment = 8
"#,
            d = p(&data),
            c = p(&ckpt)
        ),
    )
    .unwrap();
    let out = dir.path().join("docs");
    let o = learner(&["report", p(&cases), "--out", p(&out)]);
    assert!(o.status.success(), "{}", text(&o));
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.starts_with("# test table") && md.contains("Measured on "), "{md}");
    assert!(
        md.contains("| tiny model | pdp10-cluster-v | sample:8 x8 | 12 |"),
        "{md}"
    );
    let refs: std::collections::HashMap<String, f64> =
        problem::data::read_references(&dir.path().join("pdp10-cluster-v.ref.jsonl"))
            .unwrap()
            .items
            .into_iter()
            .map(|r| (r.name, r.cost))
            .collect();
    let insts = problem::data::read_instances(&data).unwrap().items;
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 3, "{csv}");
    for row in &rows {
        let lines = problem::data::read_solutions(&out.join(row[7]))
            .unwrap()
            .strict()
            .unwrap();
        assert_eq!(lines.len(), 12);
        let mut cost = 0.0;
        let mut gap = 0.0;
        let mut time = 0.0;
        for (inst, l) in insts.iter().zip(&lines) {
            let c = problem::tour::checked_cost(inst, &l.tour).expect("feasible");
            assert!((c - l.cost).abs() < 1e-9);
            cost += c / 12.0;
            gap += 100.0 * (c - refs[&l.name]) / refs[&l.name] / 12.0;
            time += l.time_s / 12.0;
        }
        let num = |k: usize| row[k].parse::<f64>().unwrap();
        assert!((num(4) - cost).abs() < 1e-9, "{row:?}: mean cost {cost}");
        assert!((num(5) - gap).abs() < 1e-9, "{row:?}: mean gap {gap}");
        assert!((num(6) - time).abs() < 1e-12, "{row:?}: time {time}");
    }
    assert!(rows[0][5].parse::<f64>().unwrap().abs() < 1e-6, "exact has no gap");
    assert!(
        rows[1][5].parse::<f64>().unwrap() > 1.0,
        "nearest neighbour is far from optimal"
    );

    // A bad case is refused, naming it, before anything runs.
    std::fs::write(
        &cases,
        format!(
            "[[case]]\ndata = \"{}\"\nsolver = \"exact\"\ndecode = \"greedy\"\n",
            p(&data)
        ),
    )
    .unwrap();
    let o = learner(&["report", p(&cases), "--out", p(&out)]);
    assert!(!o.status.success() && text(&o).contains("case 1"), "{}", text(&o));
}

#[test]
fn eval_plots_every_route_and_an_f16_export_decodes_alike() {
    let dir = tempfile::tempdir().unwrap();
    let data = head_of("pdp10-uniform-v", 5, dir.path());
    let ckpt = small_checkpoint(dir.path());
    let half = dir.path().join("half");
    let o = learner(&["export", "--checkpoint", p(&ckpt), "--out", p(&half)]);
    assert!(o.status.success() && text(&o).contains("f16"), "{}", text(&o));
    let plots = dir.path().join("plots");
    let mut costs = Vec::new();
    for c in [&ckpt, &half] {
        let out = dir.path().join("m.jsonl");
        let o = learner(&[
            "eval",
            "--data",
            p(&data),
            "--solver",
            "model",
            "--checkpoint",
            p(c),
            "--out",
            p(&out),
            "--plot",
            p(&plots),
        ]);
        assert!(o.status.success(), "{}", text(&o));
        let lines = problem::data::read_solutions(&out).unwrap().strict().unwrap();
        costs.push(lines.iter().map(|l| l.cost).sum::<f64>() / 5.0);
    }
    // f16 weights move a random model's greedy tours little (a trained one: see the README).
    assert!((costs[0] - costs[1]).abs() / costs[0] < 0.02, "{costs:?}");
    for k in 0..5 {
        let svg = std::fs::read_to_string(plots.join(format!("pdp10-uniform-v-{k:04}.svg"))).unwrap();
        assert!(svg.contains("gap") && svg.contains("model greedy"), "{svg}");
        assert_eq!(arrowheads(&svg), 11, "10 customers and the way back");
    }
}

/// `learner bench`'s last line is the JSON object the PyTorch reference prints,
/// and it names the network measured: --model picks it, a bad one is refused by name.
#[test]
fn bench_prints_its_json_line_for_the_network_asked_for() {
    let last_json = |o: &Output| -> serde_json::Value {
        assert!(o.status.success(), "{}", text(o));
        let out = String::from_utf8_lossy(&o.stdout).to_string();
        serde_json::from_str(out.lines().last().unwrap()).unwrap()
    };
    let quick = [
        "bench",
        "--problem",
        "pdp6",
        "--batch",
        "4",
        "--seconds",
        "0",
        "--min-runs",
        "1",
    ];
    let caadrl = last_json(&learner(&[&quick[..], &["--what", "greedy", "--layers", "1"]].concat()));
    assert_eq!(caadrl["variant"], "caadrl");
    assert_eq!(caadrl["layers"], 1);
    assert_eq!(caadrl["what"], "greedy");
    assert!(caadrl["instances_per_s"].as_f64().unwrap() > 0.0, "{caadrl}");
    let pomo = r#"{"variant": "pomo", "n_layers": 2}"#;
    let plain = last_json(&learner(&[&quick[..], &["--what", "train", "--model", pomo]].concat()));
    assert_eq!(plain["variant"], "pomo");
    assert_eq!(plain["layers"], 2, "--model's n_layers holds without --layers");
    assert_eq!(plain["batch"], 4);
    let bad = learner(&[&quick[..], &["--model", r#"{"variant": "transformer"}"#]].concat());
    assert!(!bad.status.success());
    assert!(
        text(&bad).contains("--model") && text(&bad).contains("variant"),
        "{}",
        text(&bad)
    );
}

/// A build without a backend's feature refuses `--backend` naming it in every
/// command that takes it, with the feature to build with, before it does any
/// work (ndarray: the one the README's test build leaves out).
#[cfg(not(feature = "ndarray"))]
#[test]
fn a_backend_this_build_lacks_is_refused_with_the_feature_to_build() {
    let dir = tempfile::tempdir().unwrap();
    let data = data_dir().join("pdp10-cluster-v.jsonl");
    let out = dir.path().join("ckpt");
    let commands: [&[&str]; 4] = [
        &["--backend", "ndarray", "--print-config"],
        &[
            "train",
            "--problem",
            "pdp10-cluster",
            "--steps",
            "1",
            "--out",
            p(&out),
            "--backend",
            "ndarray",
        ],
        &["bench", "--backend", "ndarray", "--seconds", "0", "--min-runs", "1"],
        &[
            "eval",
            "--data",
            p(&data),
            "--solver",
            "model",
            "--checkpoint",
            "../checkpoints/pdp10-cluster",
            "--backend",
            "ndarray",
        ],
    ];
    for args in commands {
        let o = learner(args);
        assert!(!o.status.success(), "learner {args:?} ran");
        let t = text(&o);
        assert!(
            t.contains("this build has no `ndarray` backend: rebuild with `--features ndarray`"),
            "learner {args:?}: {t}"
        );
    }
    assert!(!out.exists(), "train wrote a checkpoint before refusing");
    let o = std::process::Command::new(support::procs::actor_bin())
        .args(["--backend", "ndarray"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(text(&o).contains("this build has no `ndarray` backend"), "{}", text(&o));
}
