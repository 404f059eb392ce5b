//! Bounded fuzzing of the dataset readers (JSON Lines, TSPLIB, the TSPPD
//! library's `.tsp` and JSON): random mutations of valid files must come back
//! as instances or errors naming the file, never a panic, and a reader must
//! account for every line. `CAADRL_FUZZ_CASES` sets
//! the cases per property (default 256).

use problem::data::{parse_tsplib, parse_tsppd, read_instances};
use proptest::prelude::*;
use std::path::Path;

#[path = "support/mutate.rs"]
mod mutate;
use mutate::{apply, cases, edits};

const LINE: &str = r#"{"name": "f-0", "depot": [0.5, 0.5], "pickups": [[0.1, 0.2], [0.3, 0.4]], "deliveries": [[0.9, 0.1], [0.6, 0.7]]}"#;

const TSPLIB: &str = "NAME : tiny\nTYPE : PDTSP\nDIMENSION : 5\nEDGE_WEIGHT_TYPE : EUC_2D\nNODE_COORD_SECTION\n\
1 50 50\n2 10 20\n3 30 40\n4 70 80\n5 90 10\nPICKUP_AND_DELIVERY_SECTION\n1 0 0 0 0 0 0\n2 0 0 0 0 0 5\n\
3 0 0 0 0 0 4\n4 0 0 0 0 3 0\n5 0 0 0 0 2 0\nDEPOT_SECTION\n1\n-1\nEOF\n";

const TSPPD: &str = "NAME: example-2\nTYPE: TSP\nDIMENSION: 6\nEDGE_WEIGHT_TYPE: EXPLICIT\n\
EDGE_WEIGHT_FORMAT : LOWER_DIAG_ROW\nEDGE_WEIGHT_SECTION\n0\n0 0\n410 0 0\n655 0 530 0\n1210 0 1105 1320 0\n\
880 0 1040 1395 690 0\nNODE_COORD_SECTION\n+0 900 420\n-0 900 420\n+1 640 300\n-1 700 20\n+2 60 930\n-2 650 990\n\
PRECEDENCE_SECTION\n+0 -0\n+1 -1\n+2 -2\nEOF\n";

const TSPPD_JSON: &str = r#"{"name": "j", "nodes": ["+0", "-0", "+1", "-1", "+2", "-2"],
 "precedence": {"+0": "-0", "+1": "-1", "+2": "-2"},
 "edges": [[0, 0, 389, 792, 1357, 961], [0, 0, 0, 0, 0, 0], [389, 0, 0, 641, 1226, 1168],
  [792, 0, 641, 0, 1443, 1490], [1357, 0, 1226, 1443, 0, 741], [961, 0, 1168, 1490, 741, 0]]}"#;

#[test]
fn the_untouched_dataset_lines_are_read() {
    assert!(parse_tsppd(Path::new("t.tsp"), TSPPD).is_ok());
    assert!(parse_tsppd(Path::new("t.json"), TSPPD_JSON).is_ok());
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("d.jsonl");
    std::fs::write(&f, format!("{LINE}\n")).unwrap();
    let d = read_instances(&f).unwrap();
    assert_eq!((d.items.len(), d.skipped.len()), (1, 0));
    assert!(parse_tsplib(Path::new("t.pdtsp"), TSPLIB).is_ok());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_jsonl_lines_are_each_read_or_reported(e in edits(), copies in 1usize..4) {
        let text: Vec<u8> = std::iter::repeat_n(format!("{LINE}\n"), copies).collect::<String>().into_bytes();
        let text = String::from_utf8_lossy(&apply(text, &e)).to_string();
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("d.jsonl");
        std::fs::write(&f, &text).unwrap();
        let d = read_instances(&f).unwrap();
        let lines = text.lines().filter(|l| !l.trim().is_empty()).count();
        prop_assert_eq!(d.items.len() + d.skipped.len(), lines, "every non-empty line read or reported");
        for err in &d.skipped {
            prop_assert!(err.to_string().contains("d.jsonl:"), "{} does not name the file and line", err);
        }
    }

    #[test]
    fn mutated_tsplib_files_never_panic_the_reader(e in edits()) {
        let text = String::from_utf8_lossy(&apply(TSPLIB.as_bytes().to_vec(), &e)).to_string();
        let _ = parse_tsplib(Path::new("t.pdtsp"), &text);
    }

    #[test]
    fn mutated_tsppd_files_are_refused_naming_the_file_never_a_panic(e in edits(), json in any::<bool>()) {
        let base = if json { TSPPD_JSON } else { TSPPD };
        let text = String::from_utf8_lossy(&apply(base.as_bytes().to_vec(), &e)).to_string();
        if let Err(err) = parse_tsppd(Path::new("t.tsp"), &text) {
            prop_assert!(err.to_string().starts_with("t.tsp:"), "{} does not name the file and line", err);
        }
    }
}
