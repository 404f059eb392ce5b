//! Between the wire schema (`proto`) and the project's types. Decoding
//! trusts nothing: a message that does not describe a valid batch becomes a
//! [`Rejection`] naming what is wrong, never a panic.

use crate::intake::{RejectReason, Rejection};
use policy::sampling::ActorBatch;
use policy::{InputFeatures, Mixture, Norm, PolicyConfig, PomoStart, Variant};
use problem::instance::{Instance, InstanceError, Route};
use problem::solver::Solution;
use proto::v1;

/// A peer speaking another protocol version, or about another run.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PeerError {
    #[error("protocol version {theirs} is not this learner's {ours}: run the same release on both sides")]
    ProtocolVersion { ours: u32, theirs: u32 },
    #[error("run `{theirs}` is not this learner's run `{ours}`")]
    UnknownRun { ours: String, theirs: String },
}

/// Checks the version and run name every message carries.
pub fn check_peer(protocol_version: u32, run: &str, our_run: &str) -> Result<(), PeerError> {
    if protocol_version != proto::PROTOCOL_VERSION {
        return Err(PeerError::ProtocolVersion {
            ours: proto::PROTOCOL_VERSION,
            theirs: protocol_version,
        });
    }
    if run != our_run {
        return Err(PeerError::UnknownRun {
            ours: our_run.to_string(),
            theirs: run.to_string(),
        });
    }
    Ok(())
}

fn wrong_size(detail: String) -> Rejection {
    Rejection {
        reason: RejectReason::WrongSize,
        detail,
    }
}

/// Decodes a batch's instances and rollouts. Sizes and coordinates are
/// checked here; tours and costs by [`crate::intake::validate`].
pub fn batch_from_wire(m: &v1::TrajectoryBatch) -> Result<ActorBatch, Rejection> {
    let mut instances = Vec::with_capacity(m.instances.len());
    for (k, i) in m.instances.iter().enumerate() {
        let c = &i.coords;
        if c.len() < 6 || c.len() % 4 != 2 {
            return Err(wrong_size(format!(
                "instance {k} has {} coordinates; expected 2 (2n + 1) for n >= 1 pairs",
                c.len()
            )));
        }
        let pts: Vec<[f32; 2]> = c.chunks(2).map(|p| [p[0], p[1]]).collect();
        let n = (pts.len() - 1) / 2;
        let inst = Instance::new(i.name.clone(), pts[0], &pts[1..=n], &pts[n + 1..]).map_err(|e| Rejection {
            reason: match e {
                InstanceError::NonFinite { .. } => RejectReason::NonFinite,
                _ => RejectReason::WrongSize,
            },
            detail: format!("instance {k}: {e}"),
        })?;
        instances.push(inst.with_route(if i.open_route { Route::Open } else { Route::Closed }));
    }
    Ok(ActorBatch {
        actor_id: m.actor_id,
        worker_id: m.worker_id,
        weights_version: m.weights_version,
        per_instance: m.rollouts_per_instance as usize,
        instances,
        actions: m
            .rollouts
            .iter()
            .map(|r| r.actions.iter().map(|&a| a as usize).collect())
            .collect(),
        behaviour_log_prob: m.rollouts.iter().map(|r| r.behaviour_log_prob).collect(),
        costs: m.rollouts.iter().map(|r| r.cost).collect(),
        targets: m
            .targets
            .iter()
            .map(|t| {
                (!t.actions.is_empty()).then(|| Solution {
                    tour: t.actions.iter().map(|&a| a as usize).collect(),
                    cost: t.cost,
                })
            })
            .collect(),
    })
}

/// Encodes a batch (the actor's side).
pub fn batch_to_wire(b: &ActorBatch, run: &str, sequence: u64, mean_p_stay: f64) -> v1::TrajectoryBatch {
    v1::TrajectoryBatch {
        protocol_version: proto::PROTOCOL_VERSION,
        run: run.to_string(),
        actor_id: b.actor_id,
        worker_id: b.worker_id,
        sequence,
        weights_version: b.weights_version,
        rollouts_per_instance: b.per_instance as u32,
        instances: b
            .instances
            .iter()
            .map(|i| v1::Instance {
                name: i.name.clone(),
                coords: i.coords().iter().flatten().copied().collect(),
                open_route: i.route() == Route::Open,
            })
            .collect(),
        rollouts: (0..b.actions.len())
            .map(|k| v1::Rollout {
                actions: b.actions[k].iter().map(|&a| a as u32).collect(),
                behaviour_log_prob: b.behaviour_log_prob[k],
                cost: b.costs[k],
            })
            .collect(),
        mean_p_stay,
        targets: b
            .targets
            .iter()
            .map(|t| match t {
                Some(t) => v1::Target {
                    actions: t.tour.iter().map(|&a| a as u32).collect(),
                    cost: t.cost,
                },
                None => v1::Target::default(),
            })
            .collect(),
    }
}

/// The serde name of a config enum value (e.g. `no_encoder`).
fn name<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

fn parse<T: serde::de::DeserializeOwned>(field: &str, v: &str) -> Result<T, String> {
    serde_json::from_value(serde_json::Value::String(v.to_string()))
        .map_err(|_| format!("model.{field}: unknown value `{v}`"))
}

pub fn model_to_wire(c: &PolicyConfig) -> v1::ModelConfig {
    v1::ModelConfig {
        d_model: c.d_model as u32,
        n_layers: c.n_layers as u32,
        n_heads: c.n_heads as u32,
        d_ff: c.d_ff as u32,
        logit_clip: c.logit_clip,
        variant: name(&c.variant),
        input_features: name(&c.input_features),
        norm: name(&c.norm),
        mixture: name(&c.mixture),
        pomo_start: name(&c.pomo_start),
    }
}

/// Decodes and validates a model configuration, naming the bad field.
pub fn model_from_wire(m: &v1::ModelConfig) -> Result<PolicyConfig, String> {
    let c = PolicyConfig {
        d_model: m.d_model as usize,
        n_layers: m.n_layers as usize,
        n_heads: m.n_heads as usize,
        d_ff: m.d_ff as usize,
        logit_clip: m.logit_clip,
        variant: parse::<Variant>("variant", &m.variant)?,
        input_features: parse::<InputFeatures>("input_features", &m.input_features)?,
        norm: parse::<Norm>("norm", &m.norm)?,
        mixture: parse::<Mixture>("mixture", &m.mixture)?,
        pomo_start: parse::<PomoStart>("pomo_start", &m.pomo_start)?,
    };
    c.validate()?;
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use problem::{Distribution, Generator, ProblemClass};
    use prost::Message;

    #[test]
    fn batches_and_configs_round_trip_through_bytes() {
        let insts: Vec<Instance> = Generator::new(ProblemClass::new(3, Distribution::Cluster), 1)
            .take(2)
            .collect();
        let b = ActorBatch {
            actor_id: 1,
            worker_id: 2,
            weights_version: 3,
            per_instance: 1,
            instances: insts,
            actions: vec![vec![1, 2, 3, 4, 5, 6], vec![1, 4, 2, 5, 3, 6]],
            behaviour_log_prob: vec![-1.0, -2.0],
            costs: vec![1.0, 2.0],
            targets: vec![
                None,
                Some(Solution {
                    tour: vec![1, 2, 4, 3, 5, 6],
                    cost: 1.5,
                }),
            ],
        };
        let bytes = batch_to_wire(&b, "run", 9, 0.5).encode_to_vec();
        let back = batch_from_wire(&v1::TrajectoryBatch::decode(&bytes[..]).unwrap()).unwrap();
        assert_eq!(back, b);
        let mut open = b.clone();
        open.instances[1] = open.instances[1].clone().with_route(problem::Route::Open);
        let bytes = batch_to_wire(&open, "run", 9, 0.5).encode_to_vec();
        let back = batch_from_wire(&v1::TrajectoryBatch::decode(&bytes[..]).unwrap()).unwrap();
        assert_eq!(
            back.instances[1].route(),
            problem::Route::Open,
            "the route crosses the wire"
        );
        assert_eq!(back, open);
        let cfg = PolicyConfig {
            variant: Variant::NoEncoder,
            mixture: Mixture::Plain,
            ..PolicyConfig::default()
        };
        assert_eq!(model_from_wire(&model_to_wire(&cfg)).unwrap(), cfg);
        let mut bad = model_to_wire(&cfg);
        bad.variant = "transformer".into();
        assert!(model_from_wire(&bad).unwrap_err().contains("model.variant"));
        bad = model_to_wire(&cfg);
        bad.n_heads = 3;
        assert!(model_from_wire(&bad).unwrap_err().contains("n_heads"));
    }

    #[test]
    fn bad_coordinates_and_peers_are_named() {
        let mut m = v1::TrajectoryBatch::default();
        m.instances.push(v1::Instance {
            name: "x".into(),
            coords: vec![0.5, 0.5, 0.1, f32::NAN, 0.3, 0.4],
            open_route: false,
        });
        let r = batch_from_wire(&m).unwrap_err();
        assert_eq!(r.reason, RejectReason::NonFinite);
        assert!(r.detail.contains("pickups[0]"), "{r}");
        m.instances[0].coords = vec![0.5, 0.5, 0.1, 0.2];
        assert_eq!(batch_from_wire(&m).unwrap_err().reason, RejectReason::WrongSize);
        let e = check_peer(99, "a", "a").unwrap_err().to_string();
        assert!(
            e.contains("99") && e.contains(&proto::PROTOCOL_VERSION.to_string()),
            "{e}"
        );
        assert!(
            check_peer(proto::PROTOCOL_VERSION, "b", "a")
                .unwrap_err()
                .to_string()
                .contains("run `b`")
        );
        assert!(check_peer(proto::PROTOCOL_VERSION, "a", "a").is_ok());
    }
}
