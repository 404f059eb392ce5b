//! Bounded fuzzing of the wire decoder (protobuf bytes -> a checked actor
//! batch): random bytes and random mutations of a valid batch must come back
//! as a batch or a refusal, never a panic. The dataset readers' twin is the
//! problem crate's `tests/fuzz.rs`, whose edits this file shares.

use proptest::prelude::*;
use prost::Message;
use proto::v1;
use transport::intake::validate;
use transport::wire::batch_from_wire;

#[path = "../../problem/tests/support/mutate.rs"]
mod mutate;
use mutate::{apply, cases, edits};

/// A valid pdp4 batch of two instances, two rollouts each, its tours
/// visiting the pickups then the deliveries, with their true costs, and a
/// target per instance.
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
            open_route: false,
        })
        .collect();
    let tour: Vec<u32> = (1..=8).collect();
    let cost_of = |i: &v1::Instance| {
        let xy: Vec<[f32; 2]> = i.coords.chunks(2).map(|c| [c[0], c[1]]).collect();
        let inst = problem::Instance::new(&i.name, xy[0], &xy[1..5], &xy[5..]).unwrap();
        let t: Vec<usize> = tour.iter().map(|&v| v as usize).collect();
        problem::tour_cost(&inst, &t)
    };
    // Each instance's imitation target: its rollouts' tour, so the
    // mutations reach the targets' decoding and checks too.
    let targets = instances
        .iter()
        .map(|i| v1::Target {
            actions: tour.clone(),
            cost: cost_of(i),
        })
        .collect();
    let rollouts = instances
        .iter()
        .flat_map(|i| {
            let cost = cost_of(i);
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
        targets,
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
}
