//! A policy's weights as bytes (what the learner broadcasts to its actors and
//! `learner export` ships, f16 or f32), and a policy read from a checkpoint
//! directory: the pieces the actor, the evaluator and the trainer all need,
//! so none of them reaches into another for it.
//!
//! A checkpoint directory holds `model.bpk` (the weights, burnpack) and
//! `state.json` (at least `step`, `seed` and the `policy` configuration; the
//! trainer adds its optimiser's).

use crate::{Policy, PolicyConfig};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device, Tensor};
use serde::Deserialize;
use std::path::Path;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum CheckpointError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}: not a checkpoint of this project ({message})")]
    Format { path: String, message: String },
}

impl CheckpointError {
    /// Reading or writing `path` failed.
    pub fn io(path: &Path, e: impl std::fmt::Display) -> Self {
        CheckpointError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }

    /// `path` was read but does not hold what it should.
    pub fn format(path: &Path, e: impl std::fmt::Display) -> Self {
        CheckpointError::Format {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }
}

/// A policy's weights as bytes (burnpack format).
pub fn policy_to_bytes(policy: &Policy) -> Result<Vec<u8>, CheckpointError> {
    let bytes = policy
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| CheckpointError::format(Path::new("<weights>"), e))?;
    Ok(bytes.to_vec())
}

/// Casts every float parameter of a module to one dtype.
struct CastFloats(burn::tensor::DType);

impl burn::module::ModuleMapper for CastFloats {
    fn map_float<const D: usize>(&mut self, param: burn::module::Param<Tensor<D>>) -> burn::module::Param<Tensor<D>> {
        let dtype = self.0;
        param.map(|t| t.cast(dtype))
    }
}

/// A policy's weights stored as f16 (half the bytes of [`policy_to_bytes`]),
/// for shipped checkpoints; [`policy_from_bytes`] reads both and computes in f32.
pub fn policy_to_bytes_f16(policy: &Policy) -> Result<Vec<u8>, CheckpointError> {
    let half = policy.clone().map(&mut CastFloats(burn::tensor::DType::F16));
    let bytes = half
        .into_record()
        .into_bytes()
        .map_err(|e| CheckpointError::format(Path::new("<weights>"), e))?;
    Ok(bytes.to_vec())
}

/// A policy of configuration `cfg` on `device`, with weights from
/// [`policy_to_bytes`] or [`policy_to_bytes_f16`] (cast to the model's f32).
pub fn policy_from_bytes(cfg: &PolicyConfig, bytes: Vec<u8>, device: &Device) -> Result<Policy, CheckpointError> {
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| CheckpointError::format(Path::new("<weights>"), e))?;
    // try_: weights of another configuration or layout are an error to
    // report (they come from files and the network), not a panic.
    let _guard = crate::INIT.lock().unwrap_or_else(|e| e.into_inner());
    Policy::new(cfg, device)
        .try_load_record(record.cast_to_module_dtype())
        .map_err(|e| CheckpointError::format(Path::new("<weights>"), format!("{e:?}")))
}

/// Loads only the policy of a checkpoint directory, for inference on `device`.
pub fn load_policy(dir: &Path, device: &Device) -> Result<Policy, CheckpointError> {
    let cfg = read_policy_config(dir)?;
    load_weights(dir, &cfg, device)
}

/// The policy configuration in a checkpoint directory's `state.json`.
pub fn read_policy_config(dir: &Path) -> Result<PolicyConfig, CheckpointError> {
    #[derive(Deserialize)]
    struct State {
        policy: PolicyConfig,
    }
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| CheckpointError::io(&path, format!("{e} (is {} a checkpoint directory?)", dir.display())))?;
    let state: State = serde_json::from_str(&text).map_err(|e| CheckpointError::format(&path, e))?;
    Ok(state.policy)
}

/// The weights in a checkpoint directory's `model.bpk`, as a policy of
/// configuration `cfg` on `device`. Files of either tensor layout load
/// ([`current_names`]).
pub fn load_weights(dir: &Path, cfg: &PolicyConfig, device: &Device) -> Result<Policy, CheckpointError> {
    let path = dir.join("model.bpk");
    let bytes = std::fs::read(&path)
        .map_err(|e| CheckpointError::io(&path, format!("{e} (is {} a checkpoint directory?)", dir.display())))?;
    let bytes = current_names(bytes).map_err(|e| CheckpointError::format(&path, e))?;
    policy_from_bytes(cfg, bytes, device).map_err(|e| CheckpointError::format(&path, e))
}

/// The module of each tensor name's first segment in the layout written
/// before [`crate::ClusterAwareEncoder`] and [`crate::DualDecoder`] held
/// the policy's parts: the shipped checkpoints and older runs' files name
/// `layers.0.global...` what is now `encoder.layers.0.global...`.
const MOVED: [(&str, &str); 6] = [
    ("embedding", "encoder"),
    ("depot_cross", "encoder"),
    ("layers", "encoder"),
    ("intra", "decoder"),
    ("inter", "decoder"),
    ("gate", "decoder"),
];

/// Burnpack bytes with every tensor under its current name: unchanged if
/// they already are (what the learner writes and broadcasts), else
/// rewritten with the moved parts prefixed by their module.
pub fn current_names(bytes: Vec<u8>) -> Result<Vec<u8>, burn_pack::Error> {
    let moved = |name: &str| {
        let first = name.split('.').next().unwrap_or_default();
        MOVED
            .iter()
            .find(|(part, _)| *part == first)
            .map(|(_, module)| format!("{module}.{name}"))
    };
    let reader = burn_pack::Reader::from_bytes(Bytes::from_bytes_vec(bytes.clone()))?;
    if !reader.tensor_names().iter().any(|n| moved(n).is_some()) {
        return Ok(bytes);
    }
    let mut tensors = reader.into_tensors()?;
    for t in &mut tensors {
        if let Some(name) = moved(&t.name) {
            t.name = name;
        }
    }
    Ok(burn_pack::Writer::new(tensors).into_bytes()?.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::{Decode, rollout};
    use problem::rng::Pcg64;
    use problem::{Distribution, Generator, ProblemClass};

    /// `bytes` with the encoder's and decoder's prefixes taken off: the
    /// layout of the files written before those modules existed.
    fn legacy(bytes: Vec<u8>) -> Vec<u8> {
        let reader = burn_pack::Reader::from_bytes(Bytes::from_bytes_vec(bytes)).unwrap();
        let mut tensors = reader.into_tensors().unwrap();
        for t in &mut tensors {
            for prefix in ["encoder.", "decoder."] {
                if let Some(rest) = t.name.strip_prefix(prefix) {
                    t.name = rest.to_string();
                }
            }
        }
        burn_pack::Writer::new(tensors).into_bytes().unwrap().to_vec()
    }

    #[test]
    fn weights_of_the_old_layout_load_as_the_same_policy_and_current_ones_pass_unchanged() {
        let device = crate::Backend::Flex.device().unwrap();
        let cfg = PolicyConfig {
            d_model: 16,
            n_layers: 2,
            n_heads: 4,
            d_ff: 32,
            ..PolicyConfig::default()
        };
        let policy = Policy::init(&cfg, &device, 3);
        let bytes = policy_to_bytes(&policy).unwrap();
        assert_eq!(
            current_names(bytes.clone()).unwrap(),
            bytes,
            "current names are left alone"
        );
        let old = legacy(bytes.clone());
        assert_ne!(old, bytes);
        // Without the renaming the old layout does not load at all...
        assert!(policy_from_bytes(&cfg, old.clone(), &device).is_err());
        // ...with it, it is the same policy.
        let loaded = policy_from_bytes(&cfg, current_names(old).unwrap(), &device).unwrap();
        let insts: Vec<_> = Generator::new(ProblemClass::new(5, Distribution::Cluster), 1)
            .take(3)
            .collect();
        let refs: Vec<_> = insts.iter().collect();
        let tours = |p: &Policy| rollout(p, &refs, &[0; 3], Decode::Greedy, &mut Pcg64::seed(0)).rollouts;
        assert_eq!(tours(&loaded), tours(&policy));
    }
}
