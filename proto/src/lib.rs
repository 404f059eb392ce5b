//! The wire schema shared by gRPC, iceoryx2 and MCAP: `caadrl/v1/caadrl.proto`,
//! compiled at build time by prost and tonic with a vendored `protoc`.

/// The generated messages and the `Learner` service (client and server).
pub mod v1 {
    tonic::include_proto!("caadrl.v1");
}

/// Actors and learners refuse peers with another version, naming both.
/// 2: `Weights.closed` notices, which an actor of version 1 would take for
/// weights that fail their hash check. 3: `Credit` in their place; an actor
/// of version 2 would sample without it. 4: the weights' tensors are named
/// under `encoder.` and `decoder.`, which a peer of version 3 cannot load.
/// 5: `RunConfig.make_targets`, which an actor of version 4 would ignore,
/// leaving a learner that imitates actors' targets with nothing to imitate.
pub const PROTOCOL_VERSION: u32 = 5;

/// The FileDescriptorSet of the schema (with its imports), the schema data
/// MCAP's protobuf encoding asks for.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/caadrl_descriptor.bin"));

#[cfg(test)]
mod tests {
    use super::v1;
    use prost::Message;

    #[test]
    fn messages_round_trip_and_garbage_is_refused() {
        let batch = v1::TrajectoryBatch {
            protocol_version: super::PROTOCOL_VERSION,
            run: "r".into(),
            actor_id: 2,
            weights_version: 7,
            rollouts_per_instance: 1,
            instances: vec![v1::Instance {
                name: "i".into(),
                coords: vec![0.5, 0.5, 0.1, 0.2, 0.3, 0.4],
                open_route: false,
            }],
            rollouts: vec![v1::Rollout {
                actions: vec![1, 2],
                behaviour_log_prob: -0.5,
                cost: 1.25,
            }],
            ..Default::default()
        };
        let bytes = batch.encode_to_vec();
        assert_eq!(v1::TrajectoryBatch::decode(&bytes[..]).unwrap(), batch);
        assert!(v1::TrajectoryBatch::decode(&bytes[..bytes.len() - 3]).is_err());
    }

    #[test]
    fn the_descriptor_set_names_every_message() {
        let set = prost_types::FileDescriptorSet::decode(super::FILE_DESCRIPTOR_SET).unwrap();
        let file = set
            .file
            .iter()
            .find(|f| f.package() == "caadrl.v1")
            .expect("the package");
        let names: Vec<&str> = file.message_type.iter().map(|m| m.name()).collect();
        for m in ["RunConfig", "TrajectoryBatch", "Weights", "TrainMetrics"] {
            assert!(names.contains(&m), "{m} missing from {names:?}");
        }
        assert_eq!(file.service[0].method.len(), 3);
    }
}
