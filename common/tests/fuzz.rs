//! Bounded fuzzing of everything that reads input from outside: the wire
//! decoder (protobuf bytes -> a checked actor batch) and the dataset readers
//! (JSON Lines, TSPLIB). Random bytes and random mutations of valid inputs
//! must come back as a value or an error, never a panic, and a reader must
//! account for every line. `CAADRL_FUZZ_CASES` sets the cases per property
//! (default 256, which `cargo test` runs in seconds).

use common::actor_batch::validate;
use common::data::{parse_tsplib, read_instances};
use common::wire::batch_from_wire;
use proptest::prelude::*;
use prost::Message;
use proto::v1;
use std::path::Path;

fn cases() -> u32 {
    std::env::var("CAADRL_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(256)
}

/// A valid pdp4 batch of two instances, two rollouts each, its tours
/// visiting the pickups then the deliveries, with their true costs.
fn valid_batch() -> v1::TrajectoryBatch {
    let coords = |s: f32| {
        vec![
            0.5,
            0.5,
            0.1 * s,
            0.2,
            0.3,
            0.4 * s,
            0.9,
            0.1,
            0.6,
            0.7 * s,
            0.2,
            0.8,
            0.4,
            0.4,
            0.7,
            0.2,
            0.1,
            0.9,
        ]
    };
    let instances: Vec<v1::Instance> = (1..=2)
        .map(|k| v1::Instance {
            name: format!("i{k}"),
            coords: coords(k as f32),
        })
        .collect();
    let tour: Vec<u32> = (1..=8).collect();
    let rollouts = instances
        .iter()
        .flat_map(|i| {
            let xy: Vec<[f32; 2]> = i.coords.chunks(2).map(|c| [c[0], c[1]]).collect();
            let inst = common::Instance::new(&i.name, xy[0], &xy[1..5], &xy[5..]).unwrap();
            let t: Vec<usize> = tour.iter().map(|&v| v as usize).collect();
            let cost = common::tour_cost(&inst, &t);
            let tour = tour.clone();
            (0..2).map(move |_| v1::Rollout {
                actions: tour.clone(),
                behaviour_log_prob: -1.5,
                cost,
            })
        })
        .collect();
    v1::TrajectoryBatch {
        protocol_version: proto::PROTOCOL_VERSION,
        run: "fuzz".into(),
        actor_id: 3,
        weights_version: 9,
        rollouts_per_instance: 2,
        instances,
        rollouts,
        ..Default::default()
    }
}

/// What the learner does with bytes off the wire, up to training.
fn receive(bytes: &[u8]) -> Result<(), String> {
    let m = v1::TrajectoryBatch::decode(bytes).map_err(|e| e.to_string())?;
    let b = batch_from_wire(&m).map_err(|r| r.detail)?;
    let n = b.instances.first().map_or(1, |i| i.n_pairs());
    validate(&b, n, b.per_instance).map_err(|r| r.detail)
}

#[test]
fn the_untouched_valid_batch_is_accepted() {
    assert_eq!(receive(&valid_batch().encode_to_vec()), Ok(()));
}

/// One edit of a byte string: flip a bit, cut it short, or splice in bytes.
#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Cut(usize),
    Splice(usize, Vec<u8>),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(i, b)| Edit::Flip(i, b)),
        any::<usize>().prop_map(Edit::Cut),
        (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16)).prop_map(|(i, v)| Edit::Splice(i, v)),
    ];
    proptest::collection::vec(edit, 1..6)
}

fn apply(mut bytes: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        if bytes.is_empty() {
            break;
        }
        match e {
            Edit::Flip(i, bit) => {
                let i = i % bytes.len();
                bytes[i] ^= 1 << bit;
            }
            Edit::Cut(i) => bytes.truncate(i % bytes.len()),
            Edit::Splice(i, v) => {
                let i = i % bytes.len();
                bytes.splice(i..i, v.iter().copied());
            }
        }
    }
    bytes
}

const LINE: &str = r#"{"name": "f-0", "depot": [0.5, 0.5], "pickups": [[0.1, 0.2], [0.3, 0.4]], "deliveries": [[0.9, 0.1], [0.6, 0.7]]}"#;

const TSPLIB: &str = "NAME : tiny\nTYPE : PDTSP\nDIMENSION : 5\nEDGE_WEIGHT_TYPE : EUC_2D\nNODE_COORD_SECTION\n\
1 50 50\n2 10 20\n3 30 40\n4 70 80\n5 90 10\nPICKUP_AND_DELIVERY_SECTION\n1 0 0 0 0 0 0\n2 0 0 0 0 0 5\n\
3 0 0 0 0 0 4\n4 0 0 0 0 3 0\n5 0 0 0 0 2 0\nDEPOT_SECTION\n1\n-1\nEOF\n";

#[test]
fn the_untouched_dataset_lines_are_read() {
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
    fn random_bytes_never_panic_the_wire_decoder(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
        let _ = receive(&bytes);
    }

    #[test]
    fn mutated_batches_are_accepted_or_refused_never_panic(e in edits()) {
        let _ = receive(&apply(valid_batch().encode_to_vec(), &e));
    }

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
}
