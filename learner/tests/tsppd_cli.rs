//! `learner eval` on TSPPD library files as a routing engineer runs it: a
//! folder of `.tsp` files and JSON twins, explicit travel times, open routes,
//! output in the files' own labels, and a plot of an open route.

use problem::data::{read_any, read_solutions};
use std::path::{Path, PathBuf};

mod support;
use support::cli::{arrowheads, learner, p, svg_texts, text};

/// Travel times, open route (zeros into -0); optimum 2950 = +1 -1 +2 -2.
const MEAL: &str = "NAME: meal-2\nTYPE: TSP\nDIMENSION: 6\nEDGE_WEIGHT_TYPE: EXPLICIT\n\
EDGE_WEIGHT_FORMAT : LOWER_DIAG_ROW\nEDGE_WEIGHT_SECTION\n0\n0 0\n410 0 0\n655 0 530 0\n1210 0 1105 1320 0\n\
880 0 1040 1395 690 0\nNODE_COORD_SECTION\n+0 900 420\n-0 900 420\n+1 640 300\n-1 700 20\n+2 60 930\n-2 650 990\n\
PRECEDENCE_SECTION\n+0 -0\n+1 -1\n+2 -2\nEOF\n";

const RANDOM: &str = "NAME: random-2-232\nTYPE: TSP\nDIMENSION: 6\nEDGE_WEIGHT_TYPE: EUC_2D\nNODE_COORD_SECTION\n\
+0 224 358\n-0 224 358\n+1 179 754\n-1 738 117\n+2 557 736\n-2 144 640\nPRECEDENCE_SECTION\n+0 -0\n+1 -1\n+2 -2\nEOF\n";

/// The JSON twin of MEAL.
const MEAL_JSON: &str = r#"{"name": "meal-2-json", "nodes": ["+0", "-0", "+1", "-1", "+2", "-2"],
 "precedence": {"+0": "-0", "+1": "-1", "+2": "-2"},
 "edges": [[0, 0, 410, 655, 1210, 880], [0, 0, 0, 0, 0, 0], [410, 0, 0, 530, 1105, 1040],
  [655, 0, 530, 0, 1320, 1395], [1210, 0, 1105, 1320, 0, 690], [880, 0, 1040, 1395, 690, 0]]}"#;

fn library(dir: &Path) -> PathBuf {
    let lib = dir.join("lib");
    std::fs::create_dir_all(&lib).unwrap();
    std::fs::write(lib.join("meal-2.tsp"), MEAL).unwrap();
    std::fs::write(lib.join("random-2-232.tsp"), RANDOM).unwrap();
    std::fs::write(lib.join("meal-2.json"), MEAL_JSON).unwrap();
    std::fs::write(lib.join("notes.md"), "not an instance").unwrap();
    lib
}

#[test]
fn a_folder_of_library_files_is_solved_exactly_and_named_in_its_labels() {
    let dir = tempfile::tempdir().unwrap();
    let lib = library(dir.path());
    let out = dir.path().join("out.jsonl");
    let o = learner(&["eval", "--data", p(&lib), "--solver", "exact", "--out", p(&out)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("(3 instances)"), "{}", text(&o));
    let lines = read_solutions(&out).unwrap().strict().unwrap();
    let names: Vec<&str> = lines.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["meal-2-json", "meal-2", "random-2-232"], "sorted by file name");
    for l in &lines[..2] {
        assert_eq!(l.cost, 2950.0, "{}: the open route's optimum", l.name);
    }
    let raw = std::fs::read_to_string(&out).unwrap();
    assert!(raw.contains(r#""labels":["+1","-1","+2","-2"]"#), "{raw}");
    // The rounded EUC_2D costs: the line's cost is the tour's, summed in integers.
    let random = &read_any(&lib.join("random-2-232.tsp")).unwrap().items[0];
    assert_eq!(
        lines[2].cost,
        problem::tour::checked_cost(random, &lines[2].tour).unwrap()
    );
    assert_eq!(lines[2].cost.fract(), 0.0);

    // Files named one by one give the same lines, the heuristic the same optimum.
    let o = learner(&[
        "eval",
        "--data",
        p(&lib.join("meal-2.tsp")),
        p(&lib.join("random-2-232.tsp")),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("and 1 more (2 instances)") && t.contains("solver     heuristic"),
        "{t}"
    );
}

#[test]
fn the_policy_solves_files_with_coordinates_and_refuses_a_twin_without() {
    let dir = tempfile::tempdir().unwrap();
    let lib = library(dir.path());
    let policy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../checkpoints/pdp10-uniform");
    let out = dir.path().join("model.jsonl");
    let plots = dir.path().join("plots");
    let tsp = lib.join("meal-2.tsp");
    let o = learner(&[
        "eval",
        "--data",
        p(&tsp),
        "--solver",
        "model",
        "--checkpoint",
        p(&policy),
        "--out",
        p(&out),
        "--plot",
        p(&plots),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let line = &read_solutions(&out).unwrap().strict().unwrap()[0];
    let inst = &read_any(&tsp).unwrap().items[0];
    assert_eq!(
        line.cost,
        problem::tour::checked_cost(inst, &line.tour).unwrap(),
        "scored by the file's own costs"
    );
    let svg = std::fs::read_to_string(plots.join("meal-2.svg")).unwrap();
    assert_eq!(arrowheads(&svg), 4, "an open route: 4 legs, none back to +0");
    assert!(
        svg_texts(&svg).contains(&"-2".to_string()),
        "labels drawn as the file names them"
    );

    let o = learner(&[
        "eval",
        "--data",
        p(&lib.join("meal-2.json")),
        "--solver",
        "model",
        "--checkpoint",
        p(&policy),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("meal-2-json has travel costs but no coordinates"),
        "{}",
        text(&o)
    );
    // Points fitted to its travel times stand in for the coordinates it lacks.
    let fitted = dir.path().join("fitted.jsonl");
    let twin_file = lib.join("meal-2.json");
    let eval_fitted = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--data",
            p(&twin_file),
            "--solver",
            "model",
            "--checkpoint",
            p(&policy),
            "--coords",
            "fitted",
            "--out",
            p(&fitted),
        ];
        args.extend_from_slice(extra);
        learner(&args)
    };
    let twin = &read_any(&twin_file).unwrap().items[0];
    // The cost bias reads the same travel times; a negative one is refused by name.
    for extra in [&[][..], &["--decode", "sample:16", "--cost-bias", "16"]] {
        let o = eval_fitted(extra);
        assert!(o.status.success(), "{extra:?}: {}", text(&o));
        let line = &read_solutions(&fitted).unwrap().strict().unwrap()[0];
        assert_eq!(
            line.cost,
            problem::tour::checked_cost(twin, &line.tour).unwrap(),
            "{extra:?}: scored by the travel times"
        );
    }
    let o = eval_fitted(&["--cost-bias", "-1"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("--cost-bias takes a number >= 0"), "{}", text(&o));
}

#[test]
fn a_bad_file_in_a_folder_is_named_and_skipped_only_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let lib = library(dir.path());
    std::fs::write(lib.join("broken.tsp"), MEAL.replace("655 0 530 0", "655 0 x 0")).unwrap();
    let o = learner(&["eval", "--data", p(&lib)]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("broken.tsp:10: field `EDGE_WEIGHT_SECTION`: `x` is not a number"),
        "{t}"
    );
    assert!(t.contains("--skip-bad"), "{t}");
    let o = learner(&["eval", "--data", p(&lib), "--skip-bad"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("(3 instances, 1 bad lines or files skipped)"),
        "{}",
        text(&o)
    );
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = learner(&["eval", "--data", p(&empty)]);
    assert!(
        !o.status.success() && text(&o).contains("no instance files in this folder"),
        "{}",
        text(&o)
    );
}
